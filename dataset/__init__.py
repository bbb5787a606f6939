"""forgerl.dataset"""
