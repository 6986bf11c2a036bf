"""agilesight.datasets.synth: the PyBullet synthetic fisheye renderer.

Public API (imported lazily, so ``import agilesight.app.cli_render`` stays cheap):

- scenes: :class:`SceneSpec`, :class:`GateObject`, :class:`CylinderObject`, :class:`Distractor`,
  :class:`Environment`, :class:`Appearance`, :class:`PyBulletScene`;
- rendering: :class:`FisheyeRenderer` (cube-map faces → any camera model), :class:`Lighting`,
  :func:`render_pinhole`; labels: :func:`label_objects`, :func:`truth_keypoints`;
- datasets: :class:`SampleRenderer` / :class:`SamplerConfig` (image i from (seed, i)),
  :class:`RenderJob`, :func:`render_dataset`;
- flights: :func:`make_scenario`, :data:`SCENARIOS`, :class:`Scenario`, :class:`DroneModel` (one
  drone) and :class:`BatchDrone` (N drones) over one model, :class:`DroneState`,
  :class:`DroneParams`, :func:`default_T_B_C`, :class:`ScriptedPlanner`,
  :func:`simulate_flight`, :class:`ScenarioRenderer`, :class:`FlightConfig`, :func:`render_flight`.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "Appearance": "scene",
    "CylinderObject": "scene",
    "Distractor": "scene",
    "Environment": "scene",
    "GateObject": "scene",
    "PyBulletScene": "scene",
    "SceneSpec": "scene",
    "TextureSpec": "scene",
    "FisheyeRenderer": "render",
    "Lighting": "render",
    "RenderOutput": "render",
    "render_pinhole": "render",
    "label_objects": "labels",
    "truth_keypoints": "labels",
    "SampleRenderer": "sampler",
    "SamplerConfig": "sampler",
    "RenderJob": "dataset_writer",
    "render_dataset": "dataset_writer",
    "SCENARIOS": "scenarios",
    "Scenario": "scenarios",
    "ScenarioObject": "scenarios",
    "make_scenario": "scenarios",
    "BatchDrone": "dynamics",
    "DroneModel": "dynamics",
    "DroneParams": "dynamics",
    "DroneState": "dynamics",
    "default_T_B_C": "dynamics",
    "ScriptedPlanner": "planner",
    "FlightConfig": "flight",
    "ScenarioRenderer": "flight",
    "render_flight": "flight",
    "simulate_flight": "flight",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    mod = _WHERE.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{mod}"), name)
