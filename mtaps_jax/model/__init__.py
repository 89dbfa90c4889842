"""The model: parameters as frozen pytrees (`params`), the frames and geometry
(`kinematics`, Eqs. 1 to 11), the control laws (`control`, Eqs. 24 to 32), the
equations of motion (`dynamics`), the paper's presets (`presets`), and their solution
with diffrax (`simulate`, the Rosenbrock solvers in `rosenbrock`) and derivatives
through it (`grad`).

Imports only from `sea` below it.
"""
