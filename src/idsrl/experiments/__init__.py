"""Studies built on training runs: bench, sweeps, the SB3 reference, plots, tables,
statistics, videos."""
