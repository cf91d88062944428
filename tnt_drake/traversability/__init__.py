"""traversability"""
