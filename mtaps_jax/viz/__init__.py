"""Figures: time histories, fits and seas (`plots`) and the lift's animation
(`animate`). Matplotlib is imported inside the functions that draw.

Imports only from the layers below it (`identification`, `analysis`, `model`, `sea`).
"""
