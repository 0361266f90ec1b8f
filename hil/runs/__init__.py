"""What a run leaves on disk: output-path checks and atomic writes, streamed rows, tick logs,
the results folder (metrics.json, timeseries.csv) and the figures (matplotlib, imported only
when a figure is written)."""
