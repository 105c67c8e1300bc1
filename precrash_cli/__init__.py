"""The `precrash` command line: the top layer, above `policies`, `precrash_env` and `perception`."""
