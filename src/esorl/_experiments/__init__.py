"""Experiments run and checked: orchestration (run, run_sampled), assumption checks (A3, A4, E,
Remark 8), learning-rate diagnostics."""
