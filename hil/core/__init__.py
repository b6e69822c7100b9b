"""The shared core: what both sides (drive emulator and controller) use that is not the
wire itself. Imports only :mod:`protocols`; see docs/design.md §8."""
