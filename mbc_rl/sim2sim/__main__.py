from mbc_rl.sim2sim.cli import main

if __name__ == "__main__":
    main()
