"""The SLAM system: the one package that wires :mod:`frontend` to :mod:`backend`."""
