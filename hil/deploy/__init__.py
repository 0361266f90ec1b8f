"""Running on a machine's ECU gateway: the gateway configuration (checked as one file) and
systemd's sd_notify (readiness, watchdog).
"""
