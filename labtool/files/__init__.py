"""Files a user hands labtool: reads of regular files of a bounded size, writes that never follow a link.

Session folders arrive from other people (e-mail, shared drives) and options name files that
may be anything: a FIFO that would block a read for ever, /dev/zero that would fill memory, a
symbolic link planted where labtool writes. Every read of a user's file and every write into a
session or an --out path goes through here. Imports only `labtool.errors`.
"""
