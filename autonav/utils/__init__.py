"""Small shared helpers (atomic checkpoints, seeding)."""
