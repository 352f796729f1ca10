"""viewpoint stage."""
