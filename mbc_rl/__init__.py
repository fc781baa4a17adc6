"""mbc learners: ROA-PPO and the height-map VAE (stage 1), built on rsl-rl by subclassing."""
