"""What runs on the rig: kinematics, device interfaces, the twin, drivers, the live estimator.

Imports with numpy alone; vendor SDKs load lazily inside the driver that needs them.
"""

__version__ = "0.1.0"
