"""Guidance and locomotion control: pure pursuit, arc voting, grid A*, and the Guidance component."""
