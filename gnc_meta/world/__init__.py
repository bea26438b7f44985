"""The bodies landed on, as data: terrain maps imported from DTMs (dtm), shape models (shapes),
and the altimeter-accuracy study over them."""
