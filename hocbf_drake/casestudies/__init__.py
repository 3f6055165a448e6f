"""The paper's figures and tables, one module per case study.

`hocbf_drake.scenarios` holds the case studies as config dataclasses and run
functions; the modules here turn runs into what the paper shows (Figs. 1-4,
the tables behind them, the parameterization search) and are shared by the
`hocbf-drake` command (`hocbf_drake.cli`), `hocbf-drake reproduce`
(`hocbf_drake.reproduce`) and the scripts in `examples/`:

- `acc`: adaptive cruise control, Figs. 1 and 2 and the class-K table;
- `robot`: the robot at the paper's optimum, the parameterization search, Fig. 3;
- `explore`: the unknown environment, Fig. 4, the settings compared, the study;
- `check`: the Theorem 5 / Corollary 1 checks of the case studies' barriers;
- `timing`: the controller update time of the case studies' QPs.
"""
