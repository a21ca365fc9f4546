"""The components the FMUs carry: the plant, the drivetrain, the arm PID, signals, native steps."""
