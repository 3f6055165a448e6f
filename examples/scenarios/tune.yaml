# hocbf-drake tune examples/scenarios/tune.yaml --workers 2 --checkpoint tune.json
# The parameterization method (Remark 6, Algorithm 1) on the robot worst case
# in the authors' code's setting; the paper samples 2000 points.
robot:
  barrier_form: distance
  u2_lower_bound: false
samples: 200
iterations: 10
seed: 0
learning_rate: 0.01
p_box: [0.0, 3.0]
q_box: [1.0, 3.0]
