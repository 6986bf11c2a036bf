"""agilesight.policy_runtime: observations from tracks, the DRL actor, the APF baseline, the
safety watchdog and closed-loop flights.

Import-light: nothing heavy (torch, onnxruntime, pybullet) is imported here; names resolve lazily.

Public API::

    from agilesight.policy_runtime import load_policy, OBS_LAYOUT
    policy = load_policy("ppo.zip")          # SB3 PPO .zip, torch .pt/.pth or .onnx
    action = policy.act(obs)                 # (4,) raw [vx, vy, vz, vmax]

Training (``agilesight policy train``, :mod:`~agilesight.policy_runtime.train`) runs on
``env.BatchFlightEnv`` (the task of :mod:`~agilesight.policy_runtime.tasks` flown by many drones in
numpy); ``agilesight fly``, the demo and ``env.FlightEnv`` (a ``gymnasium.Env``) fly one episode
with ``sim.Episode``. Both run one simulator, vectorised over episodes: the drone model
(``datasets.synth.dynamics.step_arrays``), the rules (``sim.judge_step``: collisions with the
objects' own geometry, the gate, success) and the observation
(``observation.sequence_gate``, ``observation.build_observations``)::

    from agilesight.policy_runtime.observation import ObservationBuilder, TargetSequencer
    from agilesight.policy_runtime.action import action_to_command
    from agilesight.policy_runtime.sim import Episode, SimConfig
    from agilesight.policy_runtime.scenario_adapter import load_world, load_dynamics

    world = load_world("random", rng)
    ep = Episode(world, load_dynamics()(), SimConfig(rate_hz=40))
    builder = ObservationBuilder(TargetSequencer(world.gate_name, world.final_target(0.0)))
    est, _ = ep.perceive(); obs = builder.observe(ep.drone, est).obs      # (OBS_SIZE,) float32
    result = ep.advance(action_to_command(action, ep.drone.yaw))           # None until it ends
    # before model.save(): model.agilesight_obs_layout = policy.layout_metadata()
"""

from __future__ import annotations

from agilesight.lazy import lazy_exports

__all__ = [
    "OBS_LAYOUT",
    "OBS_LAYOUT_VERSION",
    "OBS_SIZE",
    "ActorWeights",
    "ApfPlanner",
    "DroneKinematics",
    "ObjectEstimate",
    "ObservationBuilder",
    "Policy",
    "TargetSequencer",
    "VelocityCommand",
    "action_to_command",
    "build_observation",
    "load_policy",
]

_WHERE = {
    "OBS_LAYOUT": "observation",
    "OBS_LAYOUT_VERSION": "observation",
    "OBS_SIZE": "observation",
    "DroneKinematics": "observation",
    "ObjectEstimate": "observation",
    "ObservationBuilder": "observation",
    "TargetSequencer": "observation",
    "build_observation": "observation",
    "ActorWeights": "actor",
    "ApfPlanner": "apf",
    "Policy": "policy",
    "load_policy": "policy",
    "VelocityCommand": "action",
    "action_to_command": "action",
}

__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
