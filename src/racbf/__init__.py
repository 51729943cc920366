"""racbf: responsibility-aware control barrier functions.

Implements Cosner, Chen, Leung, Pavone, *Learning Responsibility Allocations for Safe
Human-Robot Interaction with Applications to Autonomous Driving* (ICRA 2023).
"""

__version__ = "0.1.0"
