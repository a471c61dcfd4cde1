"""The simulated lab: a world with independent physics, a Khepera II that speaks the real protocol, a camera.

An independent implementation: never imports `labtool`, so tests that estimate on its data check
labtool against something labtool did not write.
"""
