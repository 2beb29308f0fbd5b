"""What features encode (read-outs), features of a data file, and why a run learned or not."""
