"""Machine sources: the machine file (TOML) and what is derived from it."""
