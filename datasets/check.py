"""``data check``: dataset QA, everything Ultralytics' loader checks and more, with safe fixes.

Checks (severity ``error`` unless said):

- data.yaml: present and valid; ``kpt_shape`` [4, 3] and ``flip_idx`` [1, 0, 3, 2] (agilesight's).
  A ``path`` field that points outside the yaml's own folder (warning: a copied or moved
  dataset would still be read from there), that does not exist (warning: Ultralytics fails), or
  that is relative (warning: Ultralytics reads it from the working directory, agilesight from the
  yaml's folder).
- splits: a ``val`` or ``test`` split that data.yaml names but that holds no image (error:
  Ultralytics' loader fails on it); an empty ``train`` split (warning: fine for a held-out set
  that is only validated on, not for training).
- label lines (as ``verify_image_label``): column count ``5 + nkpt·3``, numbers, finite, known
  class id, no value below −0.01, no keypoint coordinate above 1.01; visibility 0/1/2.
  Values slightly outside [0, 1] (within 0.01, which Ultralytics accepts): warning, fix: clip.
- keypoints outside the image (CVAT writes them): fix: v = 0 and ``0 0 0``.
- v = 0 with non-zero coordinates (warning, fix: zero them); a cylinder's 4th keypoint labelled.
- keypoints outside their box (more than half a pixel): fix: grow the box to hold them.
- duplicate objects (same class, every keypoint within 1 px): fix: drop the copy.
- corner order against the convention (gate: TL TR BR BL as seen in the image — clockwise
  on screen, not self-crossing, left→right axis towards +x and top→bottom towards +y, so any
  roll within ±90° and edge-on gates at the fisheye rim pass; cylinder: top above bottom):
  fix: re-order (gate: the cyclic start closest to upright).
- degenerate objects (no labelled keypoint, or a zero-area box with fewer than 2 labelled
  keypoints): fix: drop. Boxes under 2 px wide or high: warning (Ultralytics' augmentation
  drops them).
- images without a label file (warning: background image), label files without an image,
  unreadable images, images under 10 pixels, JPEGs without an end-of-image marker (warning), as
  Ultralytics' ``verify_image_label``.

``--fix`` rewrites only label files with fixable problems, each atomically, after copying the
original to ``ROOT/labels.bak/<same relative path>`` (an existing backup is kept: it is the
oldest original). Nothing is written without ``--fix``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from agilesight.datasets.augment import canonical_gate_order, gate_order_ok
from agilesight.datasets.yolo import label_number, label_path_for, list_split_images, read_data_yaml
from agilesight.fileio import atomic_write_bytes, atomic_write_text
from agilesight.objects import CLASS_NAMES, FLIP_IDX, KPT_SHAPE, NUM_KEYPOINTS

__all__ = ["CheckReport", "Issue", "check_dataset"]


@dataclass(frozen=True)
class Issue:
    """One finding: ``file:line: severity: message`` (line 0: the whole file)."""

    file: Path
    line: int
    severity: str
    message: str
    fixed: bool = False
    fixable: bool = False

    def __str__(self) -> str:
        where = f"{self.file}:{self.line}" if self.line else f"{self.file}"
        tag = f"{self.severity} (fixed)" if self.fixed else self.severity
        return f"{where}: {tag}: {self.message}"


@dataclass
class CheckReport:
    """All findings of a check, and counts of what was looked at."""

    root: Path
    issues: list[Issue] = field(default_factory=list)
    images: int = 0
    labels: int = 0
    objects: int = 0
    fixed_files: list[Path] = field(default_factory=list)
    backup_dir: Path | None = None

    @property
    def errors(self) -> list[Issue]:
        """Errors still present (not fixed)."""
        return [i for i in self.issues if i.severity == "error" and not i.fixed]

    @property
    def warnings(self) -> list[Issue]:
        return [i for i in self.issues if i.severity == "warning" and not i.fixed]

    def to_dict(self) -> dict:
        return {
            "root": str(self.root),
            "images": self.images,
            "label_files": self.labels,
            "objects": self.objects,
            "errors": len(self.errors),
            "warnings": len(self.warnings),
            "fixed": sum(i.fixed for i in self.issues),
            "fixed_files": [str(p) for p in self.fixed_files],
            "backup_dir": str(self.backup_dir) if self.backup_dir else None,
            "issues": [
                {
                    "file": str(i.file),
                    "line": i.line,
                    "severity": i.severity,
                    "message": i.message,
                    "fixed": i.fixed,
                }
                for i in self.issues
            ],
        }


def _image_ok(path: Path) -> tuple[int, int] | None:
    import cv2

    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError:
        return None
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        return None
    return int(img.shape[1]), int(img.shape[0])


def _jpeg_complete(path: Path) -> bool:
    with open(path, "rb") as f:
        f.seek(-2, 2)
        return f.read() == b"\xff\xd9"


class _Line:
    """Checks of one label line; ``row`` is the (possibly fixed) row or None to drop it."""

    def __init__(
        self, text: str, lineno: int, path: Path, w: int, h: int, nk: int, nd: int, names: dict
    ) -> None:
        self.issues: list[tuple[str, str, bool]] = []  # severity, message, fixable
        self.row: np.ndarray | None = None
        self.changed = False
        self.drop = False
        self._run(text, w, h, nk, nd, names)

    def add(self, sev: str, msg: str, fixable: bool = False) -> None:
        self.issues.append((sev, msg, fixable))

    def _run(self, text: str, w: int, h: int, nk: int, nd: int, names: dict) -> None:
        row = self._parse(text, nk, nd, names)
        if row is None:
            return
        cls = int(row[0])
        kp = row[5:].reshape(nk, 3)  # a view: fixes to kp are fixes to row
        box = row[1:5]
        self._fix_ranges(box, kp)
        self._unlabel_extra_keypoint(kp, cls)
        corners = self._box_holding_keypoints(box, kp, w, h)
        if corners is None:
            self.drop = True
            return
        px = kp[:, :2] * (w, h)
        self._fix_order(kp, px, cls)
        x1, y1, x2, y2 = corners
        box_new = np.array([(x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1])
        row[1:5] = np.clip(box_new, 0, 1)
        row[5:] = kp.reshape(-1)
        self.row = row
        self.cls = cls
        self.px = px

    def _parse(self, text: str, nk: int, nd: int, names: dict) -> np.ndarray | None:
        """The line as ``class, box(4), nk × (x, y, v)``, or None (and an error) when it is corrupt."""
        cols = text.split()
        if len(cols) != 5 + nk * nd:
            self.add("error", f"{len(cols)} columns, expected {5 + nk * nd} (5 + {nk}×{nd}); truncated line?")
            return None
        try:
            vals = np.array([float(c) for c in cols])
        except ValueError:
            bad = next(c for c in cols if not _isnum(c))
            self.add("error", f"not a number: {bad!r}")
            return None
        if not np.isfinite(vals).all():
            self.add("error", "non-finite value (NaN or inf)")
            return None
        if vals[0] != int(vals[0]) or int(vals[0]) not in names or int(vals[0]) not in CLASS_NAMES:
            self.add("error", f"unknown class id {cols[0]} (known: {sorted(set(names) & set(CLASS_NAMES))})")
            return None
        kp = vals[5:].reshape(nk, nd)
        if nd == 2:
            kp = np.column_stack([kp, np.where((kp > 0).any(1), 2.0, 0.0)])
        row = np.concatenate([vals[:5], kp.reshape(-1)])
        vis = row[5:].reshape(nk, 3)[:, 2]
        if not np.isin(vis, (0, 1, 2)).all():
            self.add("error", f"visibility must be 0, 1 or 2, got {vis.tolist()}")
            return None
        return row

    def _fix_ranges(self, box: np.ndarray, kp: np.ndarray) -> None:
        """Box values and keypoints outside [0, 1], and unlabelled keypoints with coordinates.

        Ultralytics: any value < -0.01, or keypoint coordinate > 1.01, is corrupt."""
        lab = kp[:, 2] > 0
        if box.min() < -0.01 or box[:2].max() > 1.01:
            self.add("error", f"box value outside [0, 1]: {box.round(4).tolist()}", fixable=True)
        elif box.min() < 0 or box[:2].max() > 1:
            self.add("warning", "box value slightly outside [0, 1] (clipped)", fixable=True)
        if (box[2:] > 1.01).any():
            self.add("error", f"box size above 1: {box[2:].round(4).tolist()}", fixable=True)
        off = lab & ((kp[:, 0] < 0) | (kp[:, 0] > 1) | (kp[:, 1] < 0) | (kp[:, 1] > 1))
        far = off & ((kp[:, :2] < -0.01) | (kp[:, :2] > 1.01)).any(1)
        near = off & ~far
        if far.any():
            self.add(
                "error", f"keypoint(s) {(np.flatnonzero(far) + 1).tolist()} outside the image (→ v = 0)", True
            )
            kp[far] = 0.0
        if near.any():
            self.add(
                "warning",
                f"keypoint(s) {(np.flatnonzero(near) + 1).tolist()} just outside [0, 1] (clipped)",
                True,
            )
            kp[near, :2] = np.clip(kp[near, :2], 0.0, 1.0)
        stale = ~lab & (kp[:, :2] != 0).any(1)
        if stale.any():
            self.add(
                "warning",
                f"keypoint(s) {(np.flatnonzero(stale) + 1).tolist()} have v = 0 but coordinates",
                True,
            )
            kp[stale] = 0.0

    def _unlabel_extra_keypoint(self, kp: np.ndarray, cls: int) -> None:
        """A keypoint labelled past the class's count (a cylinder's 4th) is zeroed."""
        need = NUM_KEYPOINTS[CLASS_NAMES[cls]]
        if (kp[need:, 2] > 0).any():
            self.add(
                "error", f"{CLASS_NAMES[cls]} has {need} keypoints but keypoint {need + 1} is labelled", True
            )
            kp[need:] = 0.0

    def _box_holding_keypoints(
        self, box: np.ndarray, kp: np.ndarray, w: int, h: int
    ) -> tuple[float, float, float, float] | None:
        """The box's corners ``x1, y1, x2, y2`` (clipped to the image, grown to hold the labelled
        keypoints), or None for a degenerate object."""
        x1, y1 = box[0] - box[2] / 2, box[1] - box[3] / 2
        x2, y2 = box[0] + box[2] / 2, box[1] + box[3] / 2
        x1, y1, x2, y2 = max(x1, 0.0), max(y1, 0.0), min(x2, 1.0), min(y2, 1.0)
        lab = kp[:, 2] > 0
        if not lab.any():
            self.add("error", "degenerate object: no labelled keypoint (dropped)", True)
            return None
        bw, bh = (x2 - x1) * w, (y2 - y1) * h
        if (bw <= 0 or bh <= 0) and lab.sum() < 2:
            self.add("error", "degenerate object: zero-area box and a single keypoint (dropped)", True)
            return None
        tol_x, tol_y = 0.5 / w + 1e-6, 0.5 / h + 1e-6
        sel = kp[lab, :2]
        if (
            (sel[:, 0] < x1 - tol_x).any()
            or (sel[:, 0] > x2 + tol_x).any()
            or (sel[:, 1] < y1 - tol_y).any()
            or (sel[:, 1] > y2 + tol_y).any()
        ):
            self.add("error", "keypoint(s) outside their box (box grown to hold them)", True)
            x1, y1 = min(x1, sel[:, 0].min()), min(y1, sel[:, 1].min())
            x2, y2 = max(x2, sel[:, 0].max()), max(y2, sel[:, 1].max())
            bw, bh = (x2 - x1) * w, (y2 - y1) * h
        if bw < 2 or bh < 2:
            self.add(
                "warning", f"box {bw:.1f}×{bh:.1f} px is under 2 px (Ultralytics' augmentation drops it)"
            )
        return x1, y1, x2, y2

    def _fix_order(self, kp: np.ndarray, px: np.ndarray, cls: int) -> None:
        """Gate corners into TL TR BR BL, a cylinder's top above its bottom (``px``: pixels)."""
        lab = kp[:, 2] > 0
        if cls == 0 and lab.all() and not gate_order_ok(px[:4]):
            perm = canonical_gate_order(px[:4])
            self.add(
                "error", f"gate corners not in TL TR BR BL order (re-ordered as {(perm + 1).tolist()})", True
            )
            kp[:4] = kp[perm]
        if cls == 1 and lab[0] and lab[2] and px[0, 1] > px[2, 1]:
            self.add("error", "cylinder top below its bottom in the image (swapped)", True)
            kp[[0, 2]] = kp[[2, 0]]


def _isnum(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _fmt_row(row: np.ndarray, nk: int) -> str:
    parts = [str(int(row[0]))] + [label_number(v) for v in row[1:5]]
    for x, y, v in row[5:].reshape(nk, 3):
        parts += [label_number(x), label_number(y), str(int(v))]
    return " ".join(parts)


def check_dataset(path: str | Path, fix: bool = False, progress: Callable | None = None) -> CheckReport:
    """Check a YOLO-pose dataset (folder or data.yaml); with ``fix`` apply the safe fixes.

    Raises:
        DatasetError: when data.yaml is missing or unreadable (nothing else can be checked).
    """
    dy = read_data_yaml(path)
    rep = CheckReport(dy.root)
    nk, _ = dy.kpt_shape
    rep.issues += _shape_issues(dy)
    rep.issues += _path_issues(dy)
    label_dirs: set[Path] = set()
    seen_labels: set[Path] = set()
    has_cyl = False
    for split, entries in dy.splits.items():
        try:
            images = list_split_images(entries)
        except Exception as e:  # noqa: BLE001 - a missing split folder is a finding, not a crash
            rep.issues.append(Issue(dy.file, 0, "error", f"split {split}: {e}"))
            continue
        if not images:
            rep.issues.append(_empty_split_issue(dy.file, split, entries))
        for entry in entries:
            if entry.is_dir():
                label_dirs.add(label_path_for(entry / "x.png").parent)
        if progress is not None:
            images = progress(images, f"check {split}", total=len(images))
        has_cyl |= _check_split_images(images, dy, rep, fix, seen_labels)
    rep.issues += _orphan_label_issues(label_dirs, seen_labels)
    if has_cyl and nk == 4 and tuple(dy.flip_idx) == FLIP_IDX:
        rep.issues.append(
            Issue(
                dy.file,
                0,
                "warning",
                "Ultralytics applies flip_idx to every class: its own fliplr scrambles cylinder keypoints; "
                "train with fliplr=0 and agilesight's augment (per-class flip)",
            )
        )
    return rep


def _shape_issues(dy) -> list[Issue]:
    """Errors about data.yaml's ``kpt_shape`` and ``flip_idx`` against agilesight's."""
    out = []
    if tuple(dy.kpt_shape) != KPT_SHAPE:
        msg = f"kpt_shape {list(dy.kpt_shape)} is not agilesight's {list(KPT_SHAPE)}"
        out.append(Issue(dy.file, 0, "error", msg))
    if dy.kpt_shape[0] == 4 and tuple(dy.flip_idx) != FLIP_IDX:
        msg = f"flip_idx {list(dy.flip_idx)} would scramble gate corners; expected {list(FLIP_IDX)}"
        out.append(Issue(dy.file, 0, "error", msg))
    return out


def _empty_split_issue(file: Path, split: str, entries: list[Path]) -> Issue:
    """An empty split: a warning for ``train`` (a held-out set), an error for the others."""
    where = ", ".join(str(e) for e in entries)
    if split == "train":
        msg = f"split train is empty ({where}): fine for a held-out set to validate on, not to train"
        return Issue(file, 0, "warning", msg)
    msg = (
        f"split {split} is empty ({where}); Ultralytics' loader fails on it "
        "(split it with 'agilesight data split DIR --val 0.2')"
    )
    return Issue(file, 0, "error", msg)


def _check_split_images(
    images: Iterable[Path], dy, rep: CheckReport, fix: bool, seen_labels: set[Path]
) -> bool:
    """Check one split's images and their label files; True when a label holds a cylinder."""
    nk, nd = dy.kpt_shape
    has_cyl = False
    stems: dict[str, Path] = {}
    for img in images:
        rep.images += 1
        if img.stem in stems and stems[img.stem].suffix != img.suffix:
            rep.issues.append(Issue(img, 0, "error", f"two images share the label of {stems[img.stem].name}"))
        stems[img.stem] = img
        size = _check_image(img, rep)
        lp = label_path_for(img)
        seen_labels.add(lp.resolve())
        if not lp.is_file():
            rep.issues.append(
                Issue(img, 0, "warning", f"image without labels (no {lp.name}: background image)")
            )
            continue
        rep.labels += 1
        has_cyl |= _check_label_file(lp, size or (1, 1), nk, nd, dy.names, rep, fix)
    return has_cyl


def _check_image(img: Path, rep: CheckReport) -> tuple[int, int] | None:
    """The image's size (None when it is missing or unreadable), its findings added to ``rep``."""
    size = _image_ok(img) if img.is_file() else None
    if size is None:
        rep.issues.append(Issue(img, 0, "error", "unreadable image" if img.exists() else "image not found"))
    elif min(size) < 10:
        rep.issues.append(Issue(img, 0, "error", f"image size {size[0]}×{size[1]} under 10 pixels"))
    if size is not None and img.suffix.lower() in (".jpg", ".jpeg") and not _jpeg_complete(img):
        rep.issues.append(Issue(img, 0, "warning", "corrupt JPEG: no end-of-image marker (truncated?)"))
    return size


def _orphan_label_issues(label_dirs: set[Path], seen_labels: set[Path]) -> list[Issue]:
    """Label files under the splits' label folders that no image names."""
    return [
        Issue(lp, 0, "error", "label file without an image")
        for d in sorted(label_dirs)
        if d.is_dir()
        for lp in sorted(d.rglob("*.txt"))
        if lp.resolve() not in seen_labels
    ]


def _path_issues(dy) -> list[Issue]:
    """Warnings about data.yaml's ``path`` field: outside the yaml's folder, or missing."""
    if dy.path is None:
        return []
    p = Path(dy.path).expanduser()
    p = p if p.is_absolute() else dy.file.parent / p
    if not p.is_dir():
        return [
            Issue(
                dy.file,
                0,
                "warning",
                f"field path {dy.path!r} is not a folder; read from the yaml's folder instead "
                "(Ultralytics fails on it: remove the path line)",
            )
        ]
    out = []
    if not Path(dy.path).expanduser().is_absolute():
        out.append(
            Issue(
                dy.file,
                0,
                "warning",
                f"field path {dy.path!r} is relative: agilesight reads it from the yaml's folder, "
                "Ultralytics from the working directory (then its datasets_dir); remove the path line, "
                "both then use the yaml's folder",
            )
        )
    here = dy.file.parent.resolve()
    there = p.resolve()
    if there != here and here not in there.parents:
        out.append(
            Issue(
                dy.file,
                0,
                "warning",
                f"field path points outside the dataset's folder, to {there}: images and labels are read "
                f"from there, not from {here} (remove the path line to use this folder)",
            )
        )
    return out


def _check_label_file(
    lp: Path, size: tuple[int, int], nk: int, nd: int, names: dict, rep: CheckReport, fix: bool
) -> bool:
    w, h = size
    try:
        lines = lp.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        rep.issues.append(Issue(lp, 0, "error", f"unreadable label file ({type(e).__name__})"))
        return False
    out_lines: list[str] = []
    file_issues: list[tuple[int, str, str, bool]] = []
    kept: list[tuple[int, _Line]] = []
    changed = False
    has_cyl = False
    for i, text in enumerate(lines, 1):
        if not text.strip():
            changed = True
            continue
        chk = _Line(text, i, lp, w, h, nk, nd, names)
        for sev, msg, fixable in chk.issues:
            file_issues.append((i, sev, msg, fixable))
        if chk.drop:
            changed = True
            continue
        if chk.row is None:
            out_lines.append(text)
            continue
        rep.objects += 1
        has_cyl |= chk.cls == 1
        dup = _duplicate_of(chk, kept, nk, w, h)
        if dup is not None:
            file_issues.append((i, "error", f"duplicate of the object on line {dup} (dropped)", True))
            changed = True
            continue
        kept.append((i, chk))
        new = _fmt_row(chk.row, nk)
        if any(f for _, _, f in chk.issues):
            changed = True
            out_lines.append(new)
        else:
            out_lines.append(text)
    do_fix = fix and changed and any(f for *_, f in file_issues)
    for i, sev, msg, fixable in file_issues:
        rep.issues.append(Issue(lp, i, sev, msg, fixed=do_fix and fixable, fixable=fixable))
    if do_fix:
        _backup(lp, rep)
        atomic_write_text(lp, "".join(line + "\n" for line in out_lines))
        rep.fixed_files.append(lp)
    return has_cyl


def _duplicate_of(chk: _Line, kept: list[tuple[int, _Line]], nk: int, w: int, h: int) -> int | None:
    """The line of an earlier object ``chk`` duplicates (same class, same labelled keypoints, each
    within 1 px), or None."""
    return next(
        (
            j
            for j, other in kept
            if other.cls == chk.cls
            and other.row is not None
            and chk.row is not None
            and np.array_equal(other.row[5:].reshape(nk, 3)[:, 2] > 0, chk.row[5:].reshape(nk, 3)[:, 2] > 0)
            and np.abs(
                (other.row[5:].reshape(nk, 3)[:, :2] - chk.row[5:].reshape(nk, 3)[:, :2]) * (w, h)
            ).max()
            <= 1.0
        ),
        None,
    )


def _backup(lp: Path, rep: CheckReport) -> None:
    root = rep.root
    try:
        rel = lp.resolve().relative_to((root / "labels").resolve())
    except ValueError:
        rel = Path(lp.name)
    bdir = root / "labels.bak"
    dst = bdir / rel
    rep.backup_dir = bdir
    if not dst.exists():
        atomic_write_bytes(dst, lp.read_bytes())
