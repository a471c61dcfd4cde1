"""Wire protocols, sans-I/O: bytes in, typed events out, and the link's state machine.

No threads, ports or clocks; imports nothing from `drivers` or `labtool`.
"""
