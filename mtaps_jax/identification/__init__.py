"""Parameter identification: weighted least squares with uncertainty (`estimate`),
starts read from the records (`starts`), the fit of records (`identify`) and its
quality (`quality`).

Imports only from `analysis`, `model` and `sea` below it.
"""
