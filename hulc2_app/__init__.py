"""hulc2-app: HULC++ (language-conditioned visual affordances + hierarchical policy) on a MuJoCo play table."""

__version__ = "0.1.0"
