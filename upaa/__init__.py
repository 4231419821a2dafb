"""upaa: unified power and admittance adaptation for a UR10e, as real-time services over Zenoh.

The repository's common/ and services/ folders install as upaa.common and upaa.services.
"""
