"""Simulation without a bus: the one closed-loop core (sample-and-hold, loop delay), batch runs
and their metrics, parameter sweeps, the plant's open-loop step response, and robustness
campaigns (campaign_spec: the request; campaign_variants: the sampled truths; campaign_metrics:
a row's figures and flags; campaign_task: one run and one task; campaign_run: running one into
a folder, with campaign_store, campaign_report and campaign_dask)."""
