"""The excitation: the ship's roll, pitch and heave as functions of time (`motion`),
and the seas that make them: regular, irregular (a JONSWAP spectrum through the
ship's RAOs) and recorded (`states`, `waves`, `rao`, `hydro`), and the rig's records
(`records`).

The lowest layer above the package's errors: it imports nothing else of the package.
"""
