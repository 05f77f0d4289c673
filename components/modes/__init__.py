"""Operation modes (seed paper Table 1) and the ModeManager component."""
