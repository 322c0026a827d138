#!/usr/bin/env bash
# Pack .jaxcache/ (the compiled programs of this card) into $1/jaxcache.tgz when it is small enough
# to carry into a later, fresh machine of the same card (< 14 MB); used by gpu_job.sh and gpu_pair.sh.
[ -d .jaxcache ] || exit 0
kb=$(du -sk .jaxcache | cut -f1); echo "compilation cache: ${kb} kB"
[ "$kb" -lt 14000 ] && tar czf "$1/jaxcache.tgz" .jaxcache
exit 0
