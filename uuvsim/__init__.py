"""Shared library of the multi-UUV co-simulation: scenarios, the UUV model, the wire codec,
topics and the Zenoh bus. Every process package imports it; only :mod:`uuvsim.bus` imports zenoh.

Importing it pins the numeric libraries to one thread (:mod:`uuvsim.threads`); every process
package imports it first, before numpy or casadi load.
"""

from uuvsim import threads as _threads

_threads.pin()
