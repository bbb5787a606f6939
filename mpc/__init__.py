"""forgerl.mpc"""
