"""navigation stage."""
