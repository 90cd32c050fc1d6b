"""contarm_vision: stereo LED tracking of the end effector."""
