"""Time-of-flight calibration: kinematics, solvers, RF cycles, Monte Carlo and planning."""
