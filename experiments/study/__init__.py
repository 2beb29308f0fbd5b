"""The study as a graph of commands (plan), their command lines, and its run on Ray."""
