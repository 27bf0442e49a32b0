"""Reproductions of the thesis' studies (installed as ``hev_gym.experiments``)."""
