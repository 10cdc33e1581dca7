"""Plant integrations: Prometheus metrics, an OPC UA server, an MQTT state/alarm publisher and a
Modbus TCP map, each off by default (metrics aside) and each reading the same live state
(:mod:`service.integrations.live`) that the REST API reports.

Nothing here runs on the ingest path: the servers poll the database for the live state and tail
the alarm journal, so a disabled integration costs nothing and an enabled one costs a few
queries per poll, whatever the ingest rate.
"""
