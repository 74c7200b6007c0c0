"""misc_agent."""
