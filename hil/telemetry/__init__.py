"""Telemetry over Eclipse Zenoh: the non-blocking publisher, the record schema, the wiring into
the service, the Zenoh configuration, and the tools, one module each (watch, recorder, plot,
status, router), on the wire helpers they and the dashboard share (wire: record keys, payloads,
JSON Lines, seq gaps) and the session a tool opens (tool_session)."""
