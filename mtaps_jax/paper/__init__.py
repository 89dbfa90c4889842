"""The paper: its Table 2 as an identification problem (`table2`), its results beside
the simulator's (`reproduce`) and the reproduction's report (`report`).

The top of the library's layers: imports from any layer below it.
"""
