"""rigidswarm: affine formation control of agent swarms over Eclipse Zenoh.

Placeholder; the public API is filled in below.
"""
