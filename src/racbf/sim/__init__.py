"""Closed-loop simulation (paper Sec. V-C): scenarios, traffic, rollouts and their metrics.

``rollout(scenario, controller)`` drives the ego through the unicycle model (eq. 10) with an
external controller, in highway-env traffic (:class:`ScenarioSpec`) or in a logged scene;
``run_scenarios`` runs many, serially or on Ray; :class:`ShieldWrapper` shields a highway-env
env with the safety filter (:mod:`racbf.sim.shield`). Heavy dependencies (highway-env, shapely,
Ray) load only when a submodule is imported.
"""

from importlib import import_module

_EXPORTS = {"ShieldWrapper": "racbf.sim.shield"}
__all__ = ["ShieldWrapper"]


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'racbf.sim' has no attribute {name!r}")
    return getattr(import_module(_EXPORTS[name]), name)
