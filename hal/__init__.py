"""Hardware abstraction layer: vehicle descriptions, the CAN bus and the DroneCAN ESC protocol.

The bottom layer: imports third-party packages only, nothing of ours.
"""
