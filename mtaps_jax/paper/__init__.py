"""The paper: its Table 2 as an identification problem (`table2`), and its results
beside the simulator's (`reproduce`), from its inputs (`inputs`), scenarios
(`scenarios`), the full-scale calibration (`calibration`) and the sensitivity
(`sensitivity`), written as the reproduction's report (`report`).

The top of the library's layers: imports from any layer below it.
"""
