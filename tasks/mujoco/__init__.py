"""Safety-Gymnasium's MuJoCo tasks, built on gymnasium's own MuJoCo envs."""
