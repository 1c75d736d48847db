"""The GTSAM backend: factors, the place subgraph, the network of places.

The only package that imports gtsam (tests aside); it converts to numpy and the project's own
dataclasses at its boundary.
"""
