"""Anti-slip grasping with the soft optical tactile pad (thesis ch. I-II): MRAC, the slip
compensation, stick/pre-slip/slip classification and the pad's tilt line inverted; the plants
they run on are the twin's, handed over by their callers. See docs/controllers.md,
"Anti-slip grasping and the tactile pad".
"""
