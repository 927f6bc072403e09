// SPDX-License-Identifier: MIT
// The c10d/Gloo process group of data-parallel training (src/train/distributed): two ranks on
// localhost (threads of this process, each with its own store client and Gloo context, as two
// processes would have) broadcast and all-reduce exactly, in buckets; a rank that stops makes the
// other fail within the timeout, naming itself and (of two) the other; the environment of torchrun is read and checked.
#include <gtest/gtest.h>
#include <torch/types.h>

#include <chrono>
#include <cstdlib>
#include <future>
#include <thread>

#include <unistd.h>

#include "test_util.h"
#include "train/distributed.h"

using namespace p3d;

namespace {

// A port of this process's own (ctest runs tests two at a time).
int test_port(int k) { return 20000 + static_cast<int>(::getpid() % 9000) * 4 + k; }

train::DistributedOptions options(int rank, int port) {
  train::DistributedOptions o;
  o.world_size = 2;
  o.rank = rank;
  o.master_port = port;
  o.timeout = std::chrono::seconds(20);
  o.bucket_bytes = 64;  // several buckets even for these small tensors
  return o;
}

}  // namespace

TEST(Distributed, TwoRanksBroadcastAndAverageExactlyInBuckets) {
  const int port = test_port(0);
  auto run = [&](int rank) {
    train::ProcessGroup pg(options(rank, port));
    EXPECT_EQ(pg.rank(), rank);
    EXPECT_EQ(pg.world_size(), 2);
    // Broadcast: rank 1 ends with rank 0's values.
    torch::Tensor w = torch::full({3, 5}, static_cast<float>(rank + 7));
    torch::Tensor v = torch::arange(4, torch::kDouble) * (rank + 1);
    pg.broadcast({w, v});
    EXPECT_TRUE(torch::equal(w, torch::full({3, 5}, 7.0f)));
    EXPECT_TRUE(torch::equal(v, torch::arange(4, torch::kDouble)));
    // Mean over ranks, float and double, with an undefined gradient skipped alike.
    torch::Tensor a = torch::arange(40, torch::kFloat).reshape({4, 10}) + 100 * rank;
    torch::Tensor b = torch::full({7}, 1.0 + rank, torch::kDouble);
    torch::Tensor c = torch::full({2, 2}, 3.0f * static_cast<float>(rank));
    pg.allreduce_mean({a, torch::Tensor(), b, c});
    EXPECT_TRUE(torch::equal(a, torch::arange(40, torch::kFloat).reshape({4, 10}) + 50));
    EXPECT_TRUE(torch::equal(b, torch::full({7}, 1.5, torch::kDouble)));
    EXPECT_TRUE(torch::equal(c, torch::full({2, 2}, 1.5f)));
    EXPECT_EQ(pg.allreduce_bytes(), 40 * 4 + 7 * 8 + 4 * 4);
    EXPECT_EQ(pg.allreduce_sum(0.25 + rank), 1.5);
    pg.barrier();
  };
  auto other = std::async(std::launch::async, run, 1);
  run(0);
  other.get();
}

TEST(Distributed, ARankThatStopsMakesTheOtherFailNamingItself) {
  const int port = test_port(1);
  auto quitter = std::async(std::launch::async, [&] {
    train::DistributedOptions o = options(1, port);
    train::ProcessGroup pg(o);
    pg.barrier();
    // Leaves without taking part in the next collective: its sockets close.
  });
  train::DistributedOptions o = options(0, port);
  o.timeout = std::chrono::seconds(5);
  train::ProcessGroup pg(o);
  pg.barrier();
  quitter.get();
  const auto t0 = std::chrono::steady_clock::now();
  torch::Tensor g = torch::ones({16});
  const std::string e = test::input_error_of([&] { pg.allreduce_mean({g}); });
  EXPECT_NE(e.find("distributed: rank 0 of 2: allreduce failed (did rank 1 stop?)"), std::string::npos) << e;
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(), 30.0);
}

TEST(Distributed, OneProcessNeedsNoCommunicationAndTheEnvironmentIsChecked) {
  train::ProcessGroup single(train::DistributedOptions{});
  torch::Tensor g = torch::full({3}, 2.0f);
  single.allreduce_mean({g});
  single.broadcast({g});
  EXPECT_TRUE(torch::equal(g, torch::full({3}, 2.0f)));
  EXPECT_EQ(single.allreduce_sum(4.5), 4.5);

  ::setenv("WORLD_SIZE", "4", 1);
  ::setenv("RANK", "3", 1);
  ::setenv("MASTER_ADDR", "10.0.0.2", 1);
  ::setenv("MASTER_PORT", "29511", 1);
  const train::DistributedOptions o = train::DistributedOptions::from_environment();
  EXPECT_EQ(o.world_size, 4);
  EXPECT_EQ(o.rank, 3);
  EXPECT_EQ(o.master_addr, "10.0.0.2");
  EXPECT_EQ(o.master_port, 29511);
  ::setenv("RANK", "4", 1);
  EXPECT_NE(test::input_error_of([] { train::DistributedOptions::from_environment(); }).find("RANK='4'"),
            std::string::npos);
  ::setenv("RANK", "1", 1);
  ::setenv("MASTER_PORT", "http", 1);
  EXPECT_NE(test::input_error_of([] { train::DistributedOptions::from_environment(); }).find("MASTER_PORT='http'"),
            std::string::npos);
  for (const char* v : {"WORLD_SIZE", "RANK", "MASTER_ADDR", "MASTER_PORT"}) ::unsetenv(v);
  EXPECT_EQ(train::DistributedOptions::from_environment().world_size, 1);
}
