"""Diversity (thesis ch. 5): DvD (behavioural diversity via determinants) and Ridge Rider."""
