"""Shipped driving-cycle data files (installed as ``hev_gym.cycles_data``).

Each CSV names its units and provenance in its ``#`` header; ``hev_gym.load_cycle`` reads them.
"""
