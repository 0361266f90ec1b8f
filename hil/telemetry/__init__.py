"""Telemetry over Eclipse Zenoh: the non-blocking publisher, the record schema, the wiring into
the service, the Zenoh configuration, and the tools (watch, record, plot, status, router)."""
