"""The fast CAN transport (docs/design.md §10): the ``hil_fast`` python-can interface
(:mod:`hil.core.transport.fast_bus`, Cannelloni v2 datagrams over loopback multicast)
and the frame ports both processes do their bus I/O through
(:mod:`hil.core.transport.port`). Import the submodules; this package re-exports
nothing, so that :mod:`hil.core.bus` and the ports can import each other's parts."""
