"""Stage 2 of Auto-Navigator and the `autonav search` pipeline (seed §3.3, Algorithm 1)."""
