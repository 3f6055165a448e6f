# A tiny parameterization search on a 12 s worst case.
robot:
  duration: 12.0
samples: 4
iterations: 1
p_box: [0.1, 0.6]
q_box: [1.0, 1.1]
