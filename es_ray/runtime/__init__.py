"""All Ray code: the `Driver` actor and its generation loop (`driver`), the `Worker` actor
(`worker`), the pool that hands offspring out (`pool`), CPUs asked for against CPUs there
(`resources`), and where the machine's CPU time went (`cpu_usage`)."""
