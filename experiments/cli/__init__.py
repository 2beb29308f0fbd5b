"""What the commands share: argparse types, Ctrl-C handling, the machine a timing was taken on."""
