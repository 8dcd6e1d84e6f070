"""The config schema: every key's type, unit, default and check; values checked in the API."""
