"""The vehicle's ground-station face: MAVLink endpoints, streams, commands, parameters, missions.

``transport`` (sockets by pymavlink URL), ``endpoint`` (pymavlink packing, parsing, signing per
endpoint), ``tlog`` (every packet in and out). The links never block the loop.
"""
