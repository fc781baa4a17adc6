"""`python -m mbc_rl.bench`: runs the command line (mbc_rl/bench/cli.py)."""

from mbc_rl.bench.cli import main

main()
