"""Analyses of closed-loop walks (Poincare map, Lyapunov function)."""
