"""Controllers behind one small interface: baselines, PID, MPC (issues 5-7)."""
