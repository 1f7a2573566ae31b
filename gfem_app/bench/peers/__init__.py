"""External solvers run side by side with ours, behind the same step(state_in, state_out, control, dt)."""
