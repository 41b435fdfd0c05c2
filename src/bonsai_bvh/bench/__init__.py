"""Benchmarking: the peers (Embree through embreex, Open3D, Mitsuba) behind one interface, and
the measurement helpers the ``bench`` command and ``benchmarks/`` scripts use."""
