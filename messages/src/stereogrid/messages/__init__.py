"""stereogrid.messages: the message layer. One validated encoder and decoder per protobuf message of
proto/stereogrid/v1; every node, tool and test encodes and decodes through it."""
