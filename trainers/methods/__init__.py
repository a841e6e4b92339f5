"""One module per training method (PICO, the primitive library, plain BC, TACO, CTC), over ``trainers.core``.

Each is listed in ``trainers.core.registry``; nothing here is imported at package import.
"""
