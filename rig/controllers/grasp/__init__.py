"""Anti-slip grasping with the soft optical tactile pad (thesis ch. I-II): the pad, LuGre
friction, MRAC, stick/pre-slip/slip classification and the gripper they command."""
