# A short ACC run: quadratic class K, p = 0.02, with the control bound.
class_k: quadratic
p: 0.02
duration: 10.0
