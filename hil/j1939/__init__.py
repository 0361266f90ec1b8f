"""The controller's and the plant emulator's J1939 node (docs/spec/j1939.md): the NAME
(:mod:`hil.j1939.name`), address claim (J1939-81), requests and acknowledgments, the
transport protocol (BAM and RTS/CTS of J1939-21) over python-can, or the kernel's CAN_J1939
socket on SocketCAN (:mod:`hil.j1939.node`)."""
