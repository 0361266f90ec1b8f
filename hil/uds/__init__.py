"""Diagnostics over UDS (ISO 14229-1) on ISO-TP (ISO 15765-2): the server beside the control
loop (its own thread), its transports (can-isotp over python-can, the kernel's CAN_ISOTP
sockets on SocketCAN), the DIDs, routines and SecurityAccess (docs/spec/uds.md)."""
