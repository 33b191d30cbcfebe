"""Shared library of the multi-UUV co-simulation: scenarios, the UUV model, the wire codec,
topics and the Zenoh bus. Every process package imports it; only :mod:`uuvsim.bus` imports zenoh.
"""
