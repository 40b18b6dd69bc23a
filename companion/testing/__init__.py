"""Test doubles for the companion: in-memory bus and links, a fake autopilot, a manual clock,
a disk that fills up."""
