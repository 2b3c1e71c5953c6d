"""Infrastructure every layer shares: errors, atomic output, compiled Functions, units, settings."""
