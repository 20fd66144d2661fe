"""Benchmarks (not tests): each prints the figures an issue asks for. A package so that mypy
names bench/irl.py `bench.irl`, distinct from the `irl` package."""
