"""Contract tests written to kill mutants (docs/mutation.md)."""
