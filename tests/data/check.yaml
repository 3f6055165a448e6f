# Theorem 5 and Corollary 1 for the robot's obstacle barrier (the paper's form).
barrier: robot
robot:
  barrier_form: squared
state_low: [20.0, 20.0, -3.141592653589793, 0.5]
state_high: [30.0, 30.0, 3.141592653589793, 2.0]
num_samples: 64
num_starts: 4
