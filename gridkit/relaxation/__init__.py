"""Relaxation of a grid on its trimmed surface (work in progress: see fair.py)."""
