"""contarm_hw: the RoboArm driver (Dynamixel Protocol 1.0 through the PIC32), its safety layer and emulator."""
