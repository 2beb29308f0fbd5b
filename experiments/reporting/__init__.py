"""The report's pieces: typed records, markdown tables, figures, statistics over seeds and
episode videos."""
