"""Vehicle description files shipped with lavctl (data; installed as ``lavctl._models``)."""
