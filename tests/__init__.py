"""The test suite of infogather_env (tiers: tests/TIERS.md)."""
