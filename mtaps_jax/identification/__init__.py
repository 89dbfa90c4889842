"""Parameter identification: records prepared for a fit (`experiments`), the fit's
free parameters and residual (`problem`), weighted least squares with uncertainty
(`estimate`), starts read from the records (`starts`), the fit itself (`identify`),
and its assessment (`assessment`, `quality`).

Imports only from `analysis`, `model` and `sea` below it.
"""
