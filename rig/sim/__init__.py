"""The digital twin of the rig (``rig=sim``): the hardware's interfaces, on simulated time."""
