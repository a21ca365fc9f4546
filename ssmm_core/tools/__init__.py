"""Tooling above the machine: benchmarks, peers (MuJoCo, Pinocchio), the symbolic package."""
