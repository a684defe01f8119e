"""What runs on the rig: kinematics, device interfaces, the twin, drivers, the live estimator.

Imports with numpy alone; vendor SDKs load lazily inside the driver that needs them.
See docs/design.md §1 and §2.
"""

__version__ = "0.1.0"
