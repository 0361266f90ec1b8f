"""The plant emulator as a CAN node: the plant's bus loop (real time or lockstep), its
sensor frames, its ground-truth rows and the faults it injects.
"""
