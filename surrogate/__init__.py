"""forgerl.surrogate"""
