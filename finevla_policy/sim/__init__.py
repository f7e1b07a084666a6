"""ManiSkill steerability suite."""
