# hocbf-drake acc examples/scenarios/acc_fig2_quadratic.yaml
# Fig. 2's quadratic run: class K p * sign(s) |s|^2 with p1 = p2 = 0.02 and
# -0.4 g <= u <= 0.4 g (the other fields: AccConfig's defaults, the paper's values).
class_k: quadratic
p: 0.02
control_bound: true
