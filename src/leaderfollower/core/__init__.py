"""The paper's equations on plain numbers and arrays: the model (1)-(3), the control laws (5),
(6), (10)-(12), (22), (24)-(25), the formation tree, the state layout and the fleet's vector field.

Imports only NumPy, Numba and :mod:`leaderfollower.signals`, so a robot's own loop can use it
without an integrator, the scenario files or a display stack.
"""
