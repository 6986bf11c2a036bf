"""Shared test fixtures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REAL_DATA = Path(__file__).resolve().parents[2] / "shared" / "real-data"


@pytest.fixture(autouse=True, scope="session")
def _evo_settings_in_a_temporary_home(tmp_path_factory):
    """evo.tools writes ~/.evo/settings.json when first imported (its path is fixed at import):
    import it once with HOME in a temporary folder, so the tests leave the user's home alone."""
    import os

    home = os.environ.get("HOME")
    os.environ["HOME"] = str(tmp_path_factory.mktemp("home"))
    try:
        import evo.tools.settings  # noqa: F401
    except ImportError:  # the tests that need evo say so themselves
        pass
    finally:
        if home is None:
            del os.environ["HOME"]
        else:
            os.environ["HOME"] = home
    yield


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture
def real_data() -> Path:
    """The real logs in ../shared/real-data (tests using it skip when it is absent)."""
    if not REAL_DATA.is_dir():
        pytest.skip("../shared/real-data not present")
    return REAL_DATA


class RrdContents:
    """A .rrd read back with rerun's own reader (``rerun.chunk.RrdReader``): per entity its rows,
    each ``(timelines, components)`` — ``timelines`` maps ``time`` (seconds) and ``frame`` to the
    row's index values (empty for static rows), ``components`` maps ``Archetype:field`` to the
    logged value (non-null only)."""

    def __init__(self, path: Path) -> None:
        from rerun.chunk import RrdReader

        self.rows: dict[str, list[tuple[dict, dict]]] = {}
        for chunk in RrdReader(path).stream():
            cols = chunk.to_record_batch().to_pydict()
            timelines = [t for t in chunk.timeline_names if t in cols]
            comps = [c for c in cols if ":" in c]
            for r in range(chunk.num_rows):
                idx = {}
                for t in timelines:
                    v = cols[t][r]
                    idx[t] = v.total_seconds() if hasattr(v, "total_seconds") else v
                vals = {c: cols[c][r] for c in comps if cols[c][r] is not None}
                self.rows.setdefault(chunk.entity_path, []).append((idx, vals))

    @property
    def entities(self) -> set[str]:
        return {e for e in self.rows if not e.startswith("/__")}

    def times(self, entity: str, component: str, timeline: str = "time") -> list:
        """Sorted index values of the rows of ``entity`` that log ``component``."""
        return sorted(i[timeline] for i, v in self.rows.get(entity, []) if component in v and timeline in i)

    def latest(self, entity: str, component: str, t: float, timeline: str = "time"):
        """``component`` of ``entity`` as the viewer shows it at ``t`` (latest-at), None when it
        was never logged or an ``rr.Clear`` of the entity (or a recursive one of a parent) came
        after it."""
        best, t_data = None, None
        for i, v in self.rows.get(entity, []):
            ti = i.get(timeline, -np.inf)
            if component in v and ti <= t and (t_data is None or ti >= t_data):
                best, t_data = v[component], ti
        if t_data is None:
            return None
        for e, rows in self.rows.items():
            own = e == entity
            if not (own or entity.startswith(e.rstrip("/") + "/")):
                continue
            for i, v in rows:
                rec = v.get("Clear:is_recursive")
                if rec is not None and (own or bool(rec[0] if isinstance(rec, list) else rec)):
                    tc = i.get(timeline, -np.inf)
                    if t_data <= tc <= t:
                        return None
        return best


@pytest.fixture
def read_rrd():
    """``read_rrd(path) -> RrdContents``."""
    return RrdContents
