"""Wrench processing: bias, filters, gravity compensation, contact-point identification."""
