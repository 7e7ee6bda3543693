"""Adapters to other IK libraries: the insertion constraint in mink (``[mink]`` extra)."""
