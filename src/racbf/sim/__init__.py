"""Closed-loop simulation (paper Sec. V-C): scenarios, traffic, rollouts and their metrics.

``rollout(scenario, controller)`` drives the ego through the unicycle model (eq. 10) with an
external controller, in highway-env traffic (:class:`ScenarioSpec`) or in a logged scene;
``run_scenarios`` runs many, serially or on Ray. Heavy dependencies (highway-env, shapely,
Ray) load only when a submodule is imported.
"""
