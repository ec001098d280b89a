"""Byte-level fakes of the lab's devices, for tests only (never imported by the product)."""
