"""Controllers, benchmark harness and plots for the driveline anti-jerk environments."""

__all__ = ["paper_figures"]
