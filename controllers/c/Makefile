# The MPC module: a shared library, a static object and the example; any C99 compiler.
#   make            double precision
#   make FLOAT=1    single precision
CC ?= cc
CFLAGS ?= -std=c99 -O3 -Wall
CPPFLAGS += -I. -Idaqp/include
ifeq ($(FLOAT),1)
CPPFLAGS += -DTS_MPC_FLOAT
endif

all: libts_mpc.so ts_mpc.o ts_mpc_main

ts_mpc.o: ts_mpc.c ts_mpc.h ts_mpc_config.h ts_mpc_tables.h ts_mpc_qp.c
	$(CC) $(CPPFLAGS) $(CFLAGS) -c ts_mpc.c -o $@

libts_mpc.so: ts_mpc.c ts_mpc.h ts_mpc_config.h ts_mpc_tables.h ts_mpc_qp.c
	$(CC) $(CPPFLAGS) $(CFLAGS) -fPIC -shared ts_mpc.c -o $@ -lm

ts_mpc_main: main.c ts_mpc.o
	$(CC) $(CPPFLAGS) $(CFLAGS) main.c ts_mpc.o -o $@ -lm

# each function's stack use (ts_mpc_stack.su) and the call graph with it (ts_mpc_stack.ci,
# GCC >= 10); the worst case along the calls: torqueshape.controllers.mpc_codegen.worst_stack
stack: ts_mpc.c
	$(CC) $(CPPFLAGS) $(CFLAGS) -fstack-usage -fcallgraph-info=su -c ts_mpc.c -o ts_mpc_stack.o

clean:
	rm -f ts_mpc.o ts_mpc_stack.o ts_mpc_stack.su ts_mpc_stack.ci libts_mpc.so ts_mpc_main

.PHONY: all stack clean
