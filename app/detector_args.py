"""The detector's command-line options, shared by ``vision val/detect/finetune``, ``track`` and ``fly``:
which refiner and corner model run behind the one-stage network (``--refiner``, ``--corners``), and the
two-stage operating point (``--candidates``, ``--candidate-conf``, ``--second-pass-min``). The detector
modules are imported when an option is applied, not when the parser is built."""

from __future__ import annotations

import argparse

from agilesight.errors import UsageError

__all__ = [
    "CANDIDATE_OPTIONS",
    "add_candidate_args",
    "add_refiner_args",
    "apply_candidate_args",
    "candidate_options_given",
    "candidate_settings",
    "refiner_option",
]


def add_refiner_args(p: argparse.ArgumentParser) -> None:
    """``--refiner`` and ``--corners`` (used by ``vision val/detect`` and ``agilesight track``)."""
    p.add_argument(
        "--refiner",
        default="auto",
        help="second-stage refiner (.onnx/.pt); 'none' = one stage; 'shipped' = the shipped one behind "
        "any detector; default: the model folder's refiner (none behind a single file)",
    )
    p.add_argument(
        "--corners",
        default="auto",
        help="the refiner's keypoint-crop model (.onnx/.pt); 'none' = without; 'shipped' = the shipped "
        "one; default: the corner model of the folder whose refiner runs",
    )


def add_candidate_args(p: argparse.ArgumentParser) -> None:
    """The two-stage operating point (``vision val/detect``): what the refiner is handed."""
    p.add_argument(
        "--candidates",
        default=None,
        metavar="N[,M]",
        help="one-stage candidates per class handed to the refiner, one number or gate,cylinder "
        "(default 4); more: higher recall, slower",
    )
    p.add_argument(
        "--candidate-conf",
        type=float,
        default=None,
        help="lowest one-stage score of a candidate (default 0.01)",
    )
    p.add_argument(
        "--second-pass-min",
        type=float,
        default=None,
        help="refiner score a candidate needs after the first pass to be cropped again (default 0.05)",
    )


#: the options of :func:`add_candidate_args` and their argparse names
CANDIDATE_OPTIONS = (
    ("--candidates", "candidates"),
    ("--candidate-conf", "candidate_conf"),
    ("--second-pass-min", "second_pass_min"),
)


def candidate_options_given(args: argparse.Namespace) -> list[str]:
    """The options of :func:`add_candidate_args` on the command line, in their order."""
    return [o for o, k in CANDIDATE_OPTIONS if getattr(args, k, None) is not None]


def candidate_settings(args: argparse.Namespace, nc: int | None = None) -> dict:
    """The options of :func:`add_candidate_args` that were given, checked (UsageError naming the
    option), as keyword arguments of :meth:`Detector.set_operating_point`; ``nc``: the detector's
    class count when known (``--candidates`` takes one number or one per class)."""
    from agilesight.vision.operating_point import OperatingPoint

    out: dict = {}
    caps = getattr(args, "candidates", None)
    if caps is not None:
        try:
            n = tuple(int(x) for x in str(caps).split(","))
        except ValueError:
            n = ()
        out["max_candidates"] = n[0] if len(n) == 1 else n
    for key in ("candidate_conf", "second_pass_min"):
        if getattr(args, key, None) is not None:
            out[key] = getattr(args, key)
    for opt, key in CANDIDATE_OPTIONS:
        name = "max_candidates" if key == "candidates" else key
        if name in out:
            p = OperatingPoint.problem(name, out[name], nc)
            if p is not None:
                raise UsageError(f"{opt} {getattr(args, key)}: {p}")
    return out


def apply_candidate_args(det, args: argparse.Namespace) -> None:
    """Set the options of :func:`add_candidate_args` on a loaded two-stage detector (UsageError on
    bad values, or when the detector has no refiner; all checked before any is set)."""
    settings = candidate_settings(args, det.config.nc)
    given = candidate_options_given(args)
    if given and det.refiner is None:
        raise UsageError(f"{given[0]}: only with a refiner (this detector runs one stage)")
    det.set_operating_point(**settings)


def refiner_option(value: str, role: str = "refiner"):
    """``--refiner`` / ``--corners`` value → what :meth:`Detector.load` takes: ``none`` → None,
    ``shipped`` → the file shipped in the package (behind any detector; ``role`` "refiner" or
    "corners"), else the value ("auto" or a path)."""
    if value in ("none", ""):
        return None
    if value == "shipped":
        from agilesight.vision.detect import shipped_refiner_path

        path = shipped_refiner_path(role)
        if path is None:
            raise UsageError(
                f"--{'corners' if role == 'corners' else 'refiner'} shipped: none ships with this install"
            )
        return str(path)
    return value
