"""Pure stages: functions from arrays and their own config slice to arrays (no I/O)."""
