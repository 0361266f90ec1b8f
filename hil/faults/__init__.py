"""Faults on purpose: the fault plan (what goes wrong, when: frame, sensor and plant
faults on the plant's timeline) and the python-can bus wrapper that injects the frame faults.
"""
