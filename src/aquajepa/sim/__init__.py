"""sim stage (being written by the lead)."""
