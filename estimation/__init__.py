"""State estimation: from the sensors and the commands applied to what a controller knows.

Between ``reduced`` (the model it uses) and ``controllers`` (which read its estimates).
"""
