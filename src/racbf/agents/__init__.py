"""Policies of the closed loop (paper Sec. V-C): the nominal driver and the filtered ego."""

from racbf.agents.base import EgoObservation, Policy, PolicyFactory, PolicyOutput

__all__ = ["EgoObservation", "Policy", "PolicyFactory", "PolicyOutput"]
