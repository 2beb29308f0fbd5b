"""experiments: the paper's runs, evaluations, analyses and reports, as commands."""

import sys

if sys.argv[:1] == ["-m"]:  # python -m experiments.<command>, while its module is found
    from experiments.cli.interrupts import install

    install()  # before the command's heavy imports
