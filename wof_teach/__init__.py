"""World of Forms, taught."""
