"""command stage."""
