"""costfield"""
