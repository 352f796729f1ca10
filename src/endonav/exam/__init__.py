"""exam stage."""
