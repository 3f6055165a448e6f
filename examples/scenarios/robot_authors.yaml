# hocbf-drake robot examples/scenarios/robot_authors.yaml
# The worst case at the paper's optimum as the authors' MATLAB code runs it:
# the distance barrier |(x, y) - (xo, yo)| - r and no lower bound u2 >= -0.5.
barrier_form: distance
u2_lower_bound: false
p1: 0.7535
p2: 0.6664
q1: 1.0046
q2: 1.0267
start: [5.0, 25.0]
obstacle: [32.0, 25.0]
radius: 7.0
destination: [45.0, 25.0000001]
