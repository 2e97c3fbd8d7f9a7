"""The foundation every part builds on: errors and the configuration machinery (no project imports)."""
