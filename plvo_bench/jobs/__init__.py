"""Jobs: what a command does, in order (render a scenario, the main job, the leaderboard, training runs)."""
