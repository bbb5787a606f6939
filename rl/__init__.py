"""forgerl.rl"""
