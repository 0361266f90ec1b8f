"""``hil bench``: the real-time benchmark (tick lateness, compute, the host's noise and I/O
floor) and its reports.
"""
