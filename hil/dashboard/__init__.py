"""``hil dashboard``: a live web dashboard of the controller telemetry (docs/dashboard.md).

A separate process, a Zenoh subscriber like any other (never imported by the controller):

- :mod:`hil.dashboard.live`: subscribers on ``swing-hil/*/controller/{telemetry,events}`` and
  a poller of each machine's ``status`` queryable;
- :mod:`hil.dashboard.recording`: a JSON Lines recording played at 1x/10x or stepped, no Zenoh;
- :mod:`hil.dashboard.hub`: per machine, the recent rows, the state timeline and the event
  markers, and what each browser has been sent;
- :mod:`hil.dashboard.markers`: the timeline markers, derived from the records and events;
- :mod:`hil.dashboard.export`: the CSV export's rows and text;
- :mod:`hil.dashboard.decimate`: min/max per pixel column (no peak is hidden);
- :mod:`hil.dashboard.server`: Starlette + uvicorn: the page, a WebSocket, the CSV export;
- ``static/``: the page (plain JavaScript and uPlot, vendored with its licence; no build step).
"""
