"""The language-conditioned affordance model (HULC++): where and how deep the instruction's object is."""
