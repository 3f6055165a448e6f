# hocbf-drake check examples/scenarios/check_robot.yaml
# Theorem 5 and Corollary 1 for the robot's obstacle barrier in the paper's
# squared form, over the approach side of the obstacle (x, y, theta, v).
barrier: robot
robot:
  barrier_form: squared
state_low: [2.0, 15.0, -3.141592653589793, 0.0]
state_high: [25.0, 35.0, 3.141592653589793, 2.0]
