"""The `momworld` command line."""
