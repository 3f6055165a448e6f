# The robot worst case as the authors' code runs it, cut at 12 s.
barrier_form: distance
u2_lower_bound: false
duration: 12.0
