"""What a policy is measured by: calling rules, exact answers from a world's transition table,
Monte Carlo estimates, the ground truth of partially observable worlds, agreement between
variance maps, and calibration of thresholds against expected expert calls."""
